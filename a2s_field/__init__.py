"""a2s middle floor: static scene, agent (bag of bones) and observer reconstruction."""
