import sys

from dualwarp.cli import main

sys.exit(main())
