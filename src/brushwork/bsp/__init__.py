"""The bsp tool (qbsp): .map to .bsp and .prt, one module per stage in pipeline order."""
