"""classical package of lanekeep."""
