"""Seeded simulated human demonstrations (the generator behind bags/)."""
