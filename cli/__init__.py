"""The `ka` command line (installed as kaoffline.cli): thin commands over the library."""
