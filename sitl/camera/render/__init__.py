"""The camera renderer's parts, one role a module; ``sitl.camera.renderer.render`` composes them.

``scene``: the value objects (what to draw, the rendered frame) and their builders; ``textures``: the
procedural ground and the marker board, persisted through a ``texture_store``; ``projection``: world ->
camera -> pixels, clipping and polygon filling; ``ground``, ``vehicle``, ``marker``: the drawing passes;
``effects``: motion blur, lighting and sensor noise.
"""
