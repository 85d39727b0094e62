"""plant/flexarm."""
