from .verdict import main

raise SystemExit(main())
