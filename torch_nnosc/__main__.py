"""``python -m torch_nnosc`` is the ``nnosc`` command."""

from .cli import main

raise SystemExit(main())
