"""Command-line front end (``imarker``). Translates arguments into library calls, nothing more."""
