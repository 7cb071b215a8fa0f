"""agents package of lanekeep."""
