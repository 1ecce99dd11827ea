"""The highway-env simulator source: layouts, signal controller, rule-following vehicles, generation."""
