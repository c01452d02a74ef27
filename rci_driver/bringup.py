"""`python -m rci_driver.bringup`, the name the ROS side expects (issue 13; the console script is
`bringup`): it forwards to the bringup tool, rci_driver.tools.bringup, the one home of its code."""

import sys

from rci_driver.tools.bringup import main

if __name__ == "__main__":
    sys.exit(main())
