from dualarm.cli import main

raise SystemExit(main())
