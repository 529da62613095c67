"""System identification: the model's coefficients fitted to logged runs, towing and thrust-stand data."""
