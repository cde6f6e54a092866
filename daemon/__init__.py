"""The live daemon, replay, alerts and the `quadfdi` command line."""
