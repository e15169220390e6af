from candrive.cli import main

raise SystemExit(main())
