"""Command-line entry points (`hfnav`)."""
