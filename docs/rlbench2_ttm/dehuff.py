import sys, struct
def decode(path, out):
    d = open(path,'rb').read()
    assert d[:4]==b'VREP'
    ver, minver, comp, ulen = struct.unpack('<iibi', d[4:17])
    data = d[1021:]
    if comp == 0:
        open(out,'wb').write(data[:ulen]); return
    # bit reader MSB-first
    bits = ''.join(format(b,'08b') for b in data)
    pos = 0
    # recover tree: node = int symbol or (a,b)
    sys.setrecursionlimit(10000)
    def rec():
        nonlocal pos
        b = bits[pos]; pos += 1
        if b == '1':
            s = int(bits[pos:pos+8],2); pos += 8
            return s
        a = rec(); c = rec()
        return (a, c)
    tree = rec()
    # build code table
    codes = {}
    def walk(n, code):
        if isinstance(n, int):
            codes[code] = n
        else:
            walk(n[0], code+'0'); walk(n[1], code+'1')
    walk(tree, '')
    maxlen = max(len(c) for c in codes)
    # lookup table approach using dict by prefix
    outb = bytearray()
    node = tree
    i = pos
    n = len(bits)
    while len(outb) < ulen:
        node = tree
        while not isinstance(node, int):
            node = node[1] if bits[i]=='1' else node[0]
            i += 1
        outb.append(node)
    open(out,'wb').write(bytes(outb))
    print(path, 'ver', ver, 'ulen', ulen, 'ok', len(outb))
for p in sys.argv[1:]:
    decode(p, p + '.raw')
