"""Loss terms, one per module, each tested on its own."""
