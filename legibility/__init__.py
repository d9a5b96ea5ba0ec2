"""The legibility baseline (McPherson & Sastry style); see the project issues. Not implemented yet."""
