"""``python -m fleet.view``: the live view's in-process demo (:mod:`fleet.view.demo`)."""

import sys

from fleet.view.demo import cli_main

sys.exit(cli_main(sys.argv[1:]))
