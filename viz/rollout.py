"""Record a random trial batch to rerun.

``python viz/rollout.py --task pushing --trials 4 --out rollout.rrd``

A thin script over ``dualwarp viz rollout`` (see ``dualwarp/cli/viz.py``).
"""

import sys

from dualwarp.cli.viz import main

if __name__ == "__main__":
    sys.exit(main(["rollout", *sys.argv[1:]]))
