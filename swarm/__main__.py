"""``python -m swarm`` entry point."""

from swarm.cli import main

raise SystemExit(main())
