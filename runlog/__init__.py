"""Run logs: schema, background writer, reader, and the CSV interchange format."""
