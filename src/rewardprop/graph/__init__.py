"""Graph construction: standardised factor features, neighbour search and edge weights."""
