"""GA-embedding walking controller (library and FMU)."""
