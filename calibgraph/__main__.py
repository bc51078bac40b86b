from calibgraph.cli import main

raise SystemExit(main())
