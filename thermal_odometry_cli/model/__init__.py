"""The paper's CNN and its loss (imports torch)."""
