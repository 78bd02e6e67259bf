"""Package data: the bundled KIT-ML -> AMASS manifest (read with contactprep.manifest)."""
