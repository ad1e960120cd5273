"""Studies: many variants of one session, their table and their figures (issue 11)."""
