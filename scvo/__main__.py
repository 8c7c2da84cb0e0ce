from scvo.cli import main

raise SystemExit(main())
