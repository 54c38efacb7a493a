import sys

from mascot_mj.cli import main

sys.exit(main())
