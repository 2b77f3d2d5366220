import sys, struct
import numpy as np
MARK = {b'EOO', b'NXT', b'EOF'}
def parse(buf, start, end):
    pos = start; out = []
    while pos + 3 <= end:
        tag = buf[pos:pos+3]
        if tag in MARK:
            out.append((tag.decode(), pos+3, 0)); pos += 3; continue
        if pos + 7 > end: break
        if not all(32 < c < 127 for c in tag): break
        (ln,) = struct.unpack('<i', buf[pos+3:pos+7])
        if ln < 0 or pos+7+ln > end: break
        out.append((tag.decode(), pos+7, ln)); pos += 7+ln
    return out, pos
def f(data): return struct.unpack('<%df' % (len(data)//4), data[:len(data)//4*4])
def qrot(q, v):
    w,x,y,z = q
    R = np.array([[1-2*(y*y+z*z), 2*(x*y-w*z), 2*(x*z+w*y)],
                  [2*(x*y+w*z), 1-2*(x*x+z*z), 2*(y*z-w*x)],
                  [2*(x*z-w*y), 2*(y*z+w*x), 1-2*(x*x+y*y)]])
    return R @ np.asarray(v)
def qmul(a,b):
    w1,x1,y1,z1=a; w2,x2,y2,z2=b
    return (w1*w2-x1*x2-y1*y2-z1*z2, w1*x2+x1*w2+y1*z2-z1*y2, w1*y2-x1*z2+y1*w2+z1*x2, w1*z2+x1*y2-y1*x2+z1*w2)
def yaw(q):
    w,x,y,z=q
    return np.degrees(np.arctan2(2*(w*z+x*y), 1-2*(y*y+z*z)))
d = open(sys.argv[1],'rb').read()
top,_ = parse(d, 0, len(d))
verts = []
objs = []
for tag, s, ln in top:
    if tag == 'VIN':
        sub,_ = parse(d, s, s+ln)
        for t2, s2, l2 in sub:
            if t2 == 'Ver':
                verts.append((s2,l2))
    elif tag in ('DMY','SHP','SNR','JNT','PRX','FSN','CAM','LGT','PTH','OCT','PCL','MIL','VSN','GRA','FRC','MIR'):
        sub,_ = parse(d, s, s+ln)
        o = {'type':tag}
        def walk(items, depth):
            for t2, s2, l2 in items:
                data = d[s2:s2+l2]
                if t2=='Cfq' and 'cfq' not in o: o['cfq']=f(data)
                elif t2=='Ids' and 'id' not in o: o['id'],o['parent']=struct.unpack('<ii',data[:8])
                elif t2=='Nme' and 'name' not in o: o['name']=data[4:].decode('latin1')
                elif t2=='Mas': o.setdefault('mass',[]).append(f(data)[0])
                elif t2=='Ine': o.setdefault('ine',[]).append(f(data))
                elif t2=='Ppr': o.setdefault('ppr',[]).append((struct.unpack('<i',data[:4])[0],)+f(data[4:16]))
                elif t2=='Vev': o.setdefault('vev',[]).append(struct.unpack('<i',data[:4])[0])
                elif t2=='Ppf': o.setdefault('ppf',[]).append(f(data))
                elif t2=='Sss' and tag=='SHP': o['sss']=data[0]
                elif t2=='Ss3' and tag=='SHP' and l2==1: o['ss3']=data[0]
                elif t2=='Ss3' and tag=='SNR' and l2==36: o['vol']=f(data)
                elif t2=='Snt' and tag=='SNR' and 'snt' not in o: o['snt']=struct.unpack('<i',data)[0]
                elif t2 in ('Cl0','Cl1','Cl2','Cl3','Cl4','Cl5'):
                    # colour sub-chunk: may be nested
                    sub3,_=parse(d,s2,s2+l2)
                    for t3,s3,l3 in sub3:
                        if t3 in ('Cl1','Cl2','Cl3') : pass
                    o.setdefault('col',[]).append(d[s2:s2+l2])
                # recurse nested
                if l2 >= 7 and t2 not in ('Ver','Ind','Nor','Ved','Mas','Ine','Cfq','Alt','Ppr','Ppf','Nme','Anm'):
                    sub2, endp = parse(d, s2, s2+l2)
                    if sub2 and endp == s2+l2 and len(sub2)>1:
                        walk(sub2, depth+1)
        walk(sub, 0)
        objs.append(o)
byid = {o.get('id'):o for o in objs}
def world(o):
    q = o['cfq'][:4]; p = np.array(o['cfq'][4:7])
    par = byid.get(o.get('parent'))
    while par is not None:
        pq = par['cfq'][:4]; pp = np.array(par['cfq'][4:7])
        p = pp + qrot(pq, p); q = qmul(pq, q)
        par = byid.get(par.get('parent'))
    return p, q
for o in objs:
    p,q = world(o)
    line = f"{o['type']} {o.get('name')!s:35} id={o.get('id')} par={(byid.get(o.get('parent')) or {}).get('name')} local=({', '.join('%.4f'%x for x in o['cfq'][4:7])}) world=({', '.join('%.4f'%x for x in p)}) yaw={yaw(q):.1f} quat=({', '.join('%.3f'%x for x in q)})"
    print(line)
    if 'mass' in o: print('     mass', ['%.4g'%m for m in o['mass']])
    if 'ppr' in o: print('     purePrimitive(type,x/diam,y,z)', [tuple(round(v,4) for v in t) for t in o['ppr']])
    if 'vev' in o:
        for vi in o['vev']:
            if 0 <= vi < len(verts):
                s2,l2 = verts[vi]
                v = np.array(f(d[s2:s2+l2])).reshape(-1,3)
                print('     verts[%d] n=%d bbox min=%s max=%s size=%s' % (vi, len(v), np.round(v.min(0),4), np.round(v.max(0),4), np.round(v.max(0)-v.min(0),4)))
    if 'sss' in o: print('     dynamic=%s respondable=%s' % (bool(o['sss']&128), bool(o.get('ss3',0)&1)))
    if 'vol' in o: print('     sensor subtype=%s offset=%.4f range=%.4f xSize=%.4f ySize=%.4f xFar=%.4f yFar=%.4f radius=%.4f radiusFar=%.4f angle=%.4f' % ((o.get('snt'),)+tuple(o['vol'])))
    if 'ppf' in o and False: print('     vertFrame', [tuple(round(x,4) for x in t) for t in o['ppf']][:3])
