"""``python -m services`` is the ``limitrace`` command."""

import sys

from services.cli import main

sys.exit(main())
