"""Jobs: the backend interface, and the embedded backend (SQLite store, blob cache, process pool)."""
