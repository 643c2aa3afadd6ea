"""The core every other package builds on: configuration, errors, atomic files, the take's folder,
the body model, marker sets and skeletal rigs. It imports nothing above it (no `pxr`, no Warp, no
stages)."""
