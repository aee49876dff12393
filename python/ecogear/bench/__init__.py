"""`ecogear-bench`: per-call cost of every method on the same machine and the same windows."""
