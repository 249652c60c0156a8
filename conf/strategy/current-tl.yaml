# Method current-tl (see hierfedcea.methods for what it shares and its source paper).
name: current-tl
