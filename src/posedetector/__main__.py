from posedetector.cli import main

raise SystemExit(main())
