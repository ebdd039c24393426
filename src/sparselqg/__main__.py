"""``python -m sparselqg``: the console script's ``main``, so that a signal
after the answer is given changes nothing here either."""

import sys

from _sparselqg_entry import main

sys.exit(main())
