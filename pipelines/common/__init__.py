"""What every pipeline uses: frame tree, row stores, pose records."""
