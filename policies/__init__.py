"""Networks, TRPO, the curriculum and the shipped base policy."""
