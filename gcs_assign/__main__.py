"""Allow `python -m gcs_assign`."""

from gcs_assign.cli import main

raise SystemExit(main())
