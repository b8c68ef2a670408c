"""The two routes to a barrier: sos_route (the paper's, phase 1 for p +- gamma) and network_route
(B for the network itself); generator.py chooses between them."""
