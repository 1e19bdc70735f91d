"""The shell: everything that touches files, figures, progress bars and messages.

cli.py parses flags and calls one function here per command; these functions resolve the
user's input through the core (ukjax.params, ukjax.sim, ...), run it, and write the outputs.
Nothing in the core imports this package.
"""
