"""`python -m bridge`: the same as `vtrack-bridge`."""

from bridge.cli import main

raise SystemExit(main())
