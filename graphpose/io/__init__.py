"""graphpose/io"""
