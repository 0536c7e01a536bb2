"""The NLP solver: IPOPT through its C interface (ipopt_c) and the solve loop with its status table (ipopt)."""
