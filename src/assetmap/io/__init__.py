"""Reading and writing sequences, maps and other artefacts."""
