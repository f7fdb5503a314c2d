"""``python -m services`` is the ``limitrace`` command."""

import sys

from .cli import main

sys.exit(main())
