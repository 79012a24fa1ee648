"""graphpose/app"""
