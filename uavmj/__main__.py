from uavmj.cli import main

raise SystemExit(main())
