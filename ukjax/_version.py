"""The one source of ukjax's version: pyproject.toml reads it (tool.setuptools.dynamic), the
package exports it as ukjax.__version__, and `ukjax --version` prints it."""
__version__ = "0.1.0"
