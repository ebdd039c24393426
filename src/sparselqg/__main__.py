"""``python -m sparselqg``."""

import sys

from .cli import main

sys.exit(main())
