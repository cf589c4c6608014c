from free_drivers.emulators.cli import main

raise SystemExit(main())
