"""The ``rad2`` command line: thin modules over plain functions."""
