"""Environments of vtsrl: the AgileX Limo on the MOSEAC map."""
