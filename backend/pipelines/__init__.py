"""Pipelines over a whole dataset, shared by `refpath run ...` and the server's job kinds."""
