"""Tasks dispatched by ``python -m pico_lab task=NAME``; each module registers its own."""
