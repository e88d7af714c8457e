"""`robotctl`, the command line over the library."""
