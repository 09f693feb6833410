"""torchrecon.matting"""
