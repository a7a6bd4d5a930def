"""The one exception every part of the SQLite store raises (re-exported by sqlite.py)."""


class StoreError(Exception):
    """The record cannot be opened or written; the message names the file and what to do."""
