"""``python -m cpgjax``: the same as the ``cpgjax`` command."""

from .cli import main

raise SystemExit(main())
