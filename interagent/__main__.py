from interagent.cli import main

raise SystemExit(main())
