from mmtp.cli import main

raise SystemExit(main())
