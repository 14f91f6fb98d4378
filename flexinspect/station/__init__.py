"""Station interfaces (Lights, Stage, Camera) and their backends."""
