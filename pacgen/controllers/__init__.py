"""The controllers stage: what a solve returns and its status codes, the IPOPT reference, the
fallback input after a failed solve, and the cffi loader of a compiled C controller."""
