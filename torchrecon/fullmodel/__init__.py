"""torchrecon.fullmodel"""
