"""``python -m fleet.view``: the live view's in-process demo (:mod:`fleet.view.demo`)."""

import sys

from fleet.view.demo import demo_main

sys.exit(demo_main(sys.argv[1:]))
