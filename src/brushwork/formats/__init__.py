"""File formats: what brushwork reads and writes, each able to read what it writes."""
