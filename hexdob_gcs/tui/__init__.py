"""The operator console (Textual). Headless modules must never import this package."""
