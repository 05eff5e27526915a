"""The VLA-OS model family: VLM backbone, planning heads, action heads, paradigms."""
