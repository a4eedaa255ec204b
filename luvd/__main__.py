from luvd.cli import main

raise SystemExit(main())
