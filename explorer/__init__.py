"""iag-explore: the viser web app for inspecting IAG live (see :mod:`explorer.app`)."""
