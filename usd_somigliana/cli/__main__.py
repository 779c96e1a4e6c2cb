"""``python -m usd_somigliana.cli``: the same as the ``usdsomigliana`` command."""

import sys

from .main import main

sys.exit(main())
