"""The control laws as a library (no I/O, no pub/sub): the catalog of laws, their parameters and the compiled
stages of the cascade."""
