import sys

from certsym.cli import main

sys.exit(main())
