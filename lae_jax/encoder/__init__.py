"""The encoder and its capture unit: the count staircase and its surrogates (quantizer), edges and latched ticks (edges), the readings types (readings) and synchronous M/T velocity (mt)."""
