"""The `chair-perception` command line."""
