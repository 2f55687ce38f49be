"""``python -m anfis_torch.fis``: the ``anfis-fis`` command line."""

import sys

from .cli import main

sys.exit(main())
