"""The error every layer raises for a configuration it refuses (parameter file, value, scenario).

It lives at the bottom of the import graph (par4_msgs_py imports nothing else of par4's), so the
node main (runtime.run_node) can turn it into exit status 2 without importing the layers above;
par4_control.config re-exports it as the name the rest of the code uses.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A parameter file or value that cannot be used; the message names file and key."""
