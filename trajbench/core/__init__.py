"""The ground every layer stands on: errors, atomic I/O, geometry, splits and source labels.

numpy and the standard library only; nothing here imports another trajbench package.
"""
