"""What a light field gives: refocused, all-in-focus and novel views, stereo, depth, stacks synthesised from it,
the browser viewer and the comparison report of several reconstructions."""
