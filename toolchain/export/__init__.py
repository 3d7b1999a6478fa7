"""Hardware files: ROM images (COE, MEM, MIF), C and VHDL headers, ONNX, test vectors, manifest."""
