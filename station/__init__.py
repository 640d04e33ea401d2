"""The ground station's `vtrack` command (entry point `station.main:main`): zenoh, files, viewers.

One module per subcommand (upload, commands, watch, fleet, review, router, doctor, calibrate), each
exposing `add_parser(subparsers)`; ground.py holds the zenoh client, csvio.py the file formats. demo and
bench come from harness/, as do the exit codes (harness/errors.py).
"""
