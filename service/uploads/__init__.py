"""Uploads: safe zip extraction, a quick look at each mesh, and content-addressed storage of the bytes."""
