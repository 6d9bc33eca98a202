"""``python -m kinsens``: the ``kinsens`` command."""

from kinsens.cli import main

raise SystemExit(main())
