"""The light tool: lightmaps from point lights, suns, glowing textures and bounces."""
