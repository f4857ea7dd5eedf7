"""calnet's built-in attributes. Each module is a plugin of its own, named by an entry point."""
