"""The wire contract of bridgenav: pydantic message types, the codec, key expressions."""
