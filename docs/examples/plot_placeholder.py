"""
Placeholder
===========

Replaced by the gallery examples.
"""

import mascot_mj

print(mascot_mj.__version__)
