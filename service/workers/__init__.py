"""Workers: the worker process (worker.py) and the supervisor that keeps the pool full (pool.py)."""
