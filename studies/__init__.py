"""studies package of lanekeep."""
