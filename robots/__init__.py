"""calnet's built-in robots. Each module is a plugin of its own, named by an entry point."""
