"""The dataset: its format, the crash-safe writer, the fast reader, validation and repair.

Import from the submodules (``schema``, ``writer``, ``reader``, ``validate``,
``repair``, ``info``); this package imports nothing heavy itself so that the
CLI stays fast.
"""
