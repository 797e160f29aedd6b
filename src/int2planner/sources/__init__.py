"""Scenario sources: the SUMO generator and the real-data adapters. Dataset specifics end here."""
