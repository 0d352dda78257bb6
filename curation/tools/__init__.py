"""Tools beside the funnel: the sample-corpus generator."""
