import sys

from piezodesign.cli import main

sys.exit(main())
