"""``python -m kinsens.cli``: the ``kinsens`` command."""

from kinsens.cli import main

raise SystemExit(main())
