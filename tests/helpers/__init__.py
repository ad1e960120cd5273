"""Shared test helpers: free ports, child processes that are always stopped, leak checks."""
