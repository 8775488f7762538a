"""``python -m teapluck.drivers.emulator``: the same as ``teapluck-device-sim``."""
from teapluck.drivers.emulator.cli import main

raise SystemExit(main())
