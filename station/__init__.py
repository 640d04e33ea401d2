"""The ground station's `vtrack` command: the one part of vtrack that does I/O (zenoh, files, viewers).

One module per subcommand (upload, commands, watch, fleet, review, router; demo and bench with
issue 6), each exposing `add_parser(subparsers)`; ground.py holds the zenoh client, csvio.py the
file formats, errors.py the exit codes.
"""
