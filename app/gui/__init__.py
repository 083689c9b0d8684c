"""The PySide6 desktop program: a view and controller over the engine (no processing logic here)."""
