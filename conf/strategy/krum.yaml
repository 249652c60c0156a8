# Method krum (see hierfedcea.methods for what it shares and its source paper).
name: krum
