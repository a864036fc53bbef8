"""`python -m pixarmesh` is the `pixarmesh` command."""

from pixarmesh.cli import main

raise SystemExit(main())
