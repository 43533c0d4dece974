"""``python -m mock_vehicle``."""

from mock_vehicle.cli import main

raise SystemExit(main())
