from teleop_aog.cli import main

raise SystemExit(main())
