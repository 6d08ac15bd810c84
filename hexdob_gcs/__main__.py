from hexdob_gcs.cli import main

raise SystemExit(main())
