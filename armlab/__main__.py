from armlab.cli import main

raise SystemExit(main())
