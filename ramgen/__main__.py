import sys

from ramgen.cli import main

sys.exit(main())
