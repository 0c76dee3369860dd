"""The shipped study files (thesis chapters 5 and 6); `codesign study NAME`
finds them by name."""
