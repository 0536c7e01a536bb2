"""What a person looks at: figures, the rendered video and the self-contained 3D viewer."""
