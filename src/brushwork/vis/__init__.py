"""The vis tool: the potentially visible set of every leaf from the portal file."""
