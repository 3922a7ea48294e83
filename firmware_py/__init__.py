"""firmware_py"""
