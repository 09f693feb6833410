"""torchrecon.eval"""
