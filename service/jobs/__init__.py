"""Jobs: the storage models, the store (the only code that changes a status) and the job service functions."""
