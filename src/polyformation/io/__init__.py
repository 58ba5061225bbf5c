"""Files in and out: the scenario schema and loader, its generated reference, and the writing
and reading of result folders (atomic; no engines imported)."""
