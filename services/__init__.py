"""The bridgenav processes: each subscribes, calls the library, and publishes."""
