"""Heatmaps and proposals of a scan.

``python viz/affordance.py --checkpoint RUN --scan FILE --task 1,0,0 --out heat.rrd``

A thin script over ``dualwarp viz affordance`` (see ``dualwarp/cli/viz.py``).
"""

import sys

from dualwarp.cli.viz import main

if __name__ == "__main__":
    sys.exit(main(["affordance", *sys.argv[1:]]))
