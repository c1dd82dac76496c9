from demograsp.cli import main

raise SystemExit(main())
