"""graphpose/calibrate"""
