"""Built-in characters, model input (OBJ/PLY/OFF, TGF, DMAT) and automatic skinning weights."""
