"""graphpose/sim"""
