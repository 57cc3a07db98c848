# Copy-paste composites for training the motion model: one DAVIS object pasted onto another DAVIS sequence.
# Written by benchmarks/paste_sequences.py (docs/gmm.md, "Copy-paste composites of the real sequences").
# Use after catalogs/davis.yaml: without 'path' each entry reads the DAVIS root of its davis_<sequence> entry
# (the one &davis_root setting). The ingest stage generates the frames into the data directory.
extend: true
sequences:
  paste_blackswan__bmx-trees: {source: davis, sequence: blackswan, paste: {objects: [bmx-trees], coverage: 0.14554425309821817, drift: 0.1809360141291611, seed: 0}}
  paste_blackswan__camel: {source: davis, sequence: blackswan, paste: {objects: [camel], coverage: 0.056146028590429206, drift: 0.10495829065855873, seed: 1}}
  paste_blackswan__cows: {source: davis, sequence: blackswan, paste: {objects: [cows], coverage: 0.17199053588004087, drift: 0.3738266731833165, seed: 2}}
  paste_bmx-trees__breakdance: {source: davis, sequence: bmx-trees, paste: {objects: [breakdance], coverage: 0.14099536636507698, drift: 0.3188489682951996, seed: 3}}
  paste_bmx-trees__car-shadow: {source: davis, sequence: bmx-trees, paste: {objects: [car-shadow], coverage: 0.13154374871981345, drift: 0.3805217271363305, seed: 4}}
  paste_bmx-trees__dog: {source: davis, sequence: bmx-trees, paste: {objects: [dog], coverage: 0.17237803311822986, drift: 0.10082155005104443, seed: 5}}
  paste_breakdance__camel: {source: davis, sequence: breakdance, paste: {objects: [camel], coverage: 0.17861064148813544, drift: 0.1100756725916393, seed: 6}}
  paste_breakdance__cows: {source: davis, sequence: breakdance, paste: {objects: [cows], coverage: 0.15944831696449163, drift: 0.1526966861807677, seed: 7}}
  paste_breakdance__drift-straight: {source: davis, sequence: breakdance, paste: {objects: [drift-straight], coverage: 0.17947683835248301, drift: 0.26243836607472754, seed: 8}}
  paste_camel__car-shadow: {source: davis, sequence: camel, paste: {objects: [car-shadow], coverage: 0.09495678358060772, drift: 0.22680616635929757, seed: 9}}
  paste_camel__dog: {source: davis, sequence: camel, paste: {objects: [dog], coverage: 0.05424795067181945, drift: 0.13728498294986918, seed: 10}}
  paste_camel__horsejump-high: {source: davis, sequence: camel, paste: {objects: [horsejump-high], coverage: 0.15059366220404458, drift: 0.29415685347227505, seed: 11}}
  paste_car-shadow__cows: {source: davis, sequence: car-shadow, paste: {objects: [cows], coverage: 0.1423077667221881, drift: 0.21510326627856505, seed: 12}}
  paste_car-shadow__drift-straight: {source: davis, sequence: car-shadow, paste: {objects: [drift-straight], coverage: 0.1995814903683817, drift: 0.39425060163286907, seed: 13}}
  paste_car-shadow__libby: {source: davis, sequence: car-shadow, paste: {objects: [libby], coverage: 0.15283129767210424, drift: 0.2951377828803449, seed: 14}}
  paste_cows__dog: {source: davis, sequence: cows, paste: {objects: [dog], coverage: 0.15326700958564105, drift: 0.21667642719373115, seed: 15}}
  paste_cows__horsejump-high: {source: davis, sequence: cows, paste: {objects: [horsejump-high], coverage: 0.07026447575336169, drift: 0.31644650205822455, seed: 16}}
  paste_cows__motocross-jump: {source: davis, sequence: cows, paste: {objects: [motocross-jump], coverage: 0.1288031483713589, drift: 0.19307256266768671, seed: 17}}
  paste_dog__drift-straight: {source: davis, sequence: dog, paste: {objects: [drift-straight], coverage: 0.12287530382476837, drift: 0.36684635030470014, seed: 18}}
  paste_dog__libby: {source: davis, sequence: dog, paste: {objects: [libby], coverage: 0.19010652739343747, drift: 0.20733855901272108, seed: 19}}
  paste_dog__paragliding-launch: {source: davis, sequence: dog, paste: {objects: [paragliding-launch], coverage: 0.13572947460946416, drift: 0.19656081732278266, seed: 20}}
  paste_drift-straight__horsejump-high: {source: davis, sequence: drift-straight, paste: {objects: [horsejump-high], coverage: 0.13914500452995454, drift: 0.20137336765213998, seed: 21}}
  paste_drift-straight__motocross-jump: {source: davis, sequence: drift-straight, paste: {objects: [motocross-jump], coverage: 0.1087428500792242, drift: 0.36708230560143773, seed: 22}}
  paste_drift-straight__scooter-black: {source: davis, sequence: drift-straight, paste: {objects: [scooter-black], coverage: 0.08407363903000697, drift: 0.28695614340581277, seed: 23}}
  paste_horsejump-high__libby: {source: davis, sequence: horsejump-high, paste: {objects: [libby], coverage: 0.06260230153735773, drift: 0.3497932442960194, seed: 24}}
  paste_horsejump-high__paragliding-launch: {source: davis, sequence: horsejump-high, paste: {objects: [paragliding-launch], coverage: 0.16806474612330252, drift: 0.17181083289788568, seed: 25}}
  paste_horsejump-high__soapbox: {source: davis, sequence: horsejump-high, paste: {objects: [soapbox], coverage: 0.18147263462160562, drift: 0.1175704104415583, seed: 26}}
  paste_libby__motocross-jump: {source: davis, sequence: libby, paste: {objects: [motocross-jump], coverage: 0.10041755908184907, drift: 0.14508384006845174, seed: 27}}
  paste_libby__scooter-black: {source: davis, sequence: libby, paste: {objects: [scooter-black], coverage: 0.11755090499739305, drift: 0.33889728108618833, seed: 28}}
  paste_libby__blackswan: {source: davis, sequence: libby, paste: {objects: [blackswan], coverage: 0.08459633134906212, drift: 0.11560639031932289, seed: 29}}
  paste_motocross-jump__paragliding-launch: {source: davis, sequence: motocross-jump, paste: {objects: [paragliding-launch], coverage: 0.11068277597322924, drift: 0.1595539133527766, seed: 30}}
  paste_motocross-jump__soapbox: {source: davis, sequence: motocross-jump, paste: {objects: [soapbox], coverage: 0.06361295684286829, drift: 0.27409971579605524, seed: 31}}
  paste_motocross-jump__bmx-trees: {source: davis, sequence: motocross-jump, paste: {objects: [bmx-trees], coverage: 0.09480441992283839, drift: 0.3015984633869079, seed: 32}}
  paste_paragliding-launch__scooter-black: {source: davis, sequence: paragliding-launch, paste: {objects: [scooter-black], coverage: 0.079927316595232, drift: 0.3826339331519494, seed: 33}}
  paste_paragliding-launch__blackswan: {source: davis, sequence: paragliding-launch, paste: {objects: [blackswan], coverage: 0.10476652523672429, drift: 0.13164858387106887, seed: 34}}
  paste_paragliding-launch__breakdance: {source: davis, sequence: paragliding-launch, paste: {objects: [breakdance], coverage: 0.1443662227309564, drift: 0.37814636592036033, seed: 35}}
  paste_scooter-black__soapbox: {source: davis, sequence: scooter-black, paste: {objects: [soapbox], coverage: 0.1160565732073676, drift: 0.38637714810722124, seed: 36}}
  paste_scooter-black__bmx-trees: {source: davis, sequence: scooter-black, paste: {objects: [bmx-trees], coverage: 0.12498437205314707, drift: 0.2275685874547227, seed: 37}}
  paste_scooter-black__camel: {source: davis, sequence: scooter-black, paste: {objects: [camel], coverage: 0.14303201780230668, drift: 0.3985289515705973, seed: 38}}
  paste_soapbox__blackswan: {source: davis, sequence: soapbox, paste: {objects: [blackswan], coverage: 0.19234155124066482, drift: 0.23801354179272885, seed: 39}}
  paste_soapbox__breakdance: {source: davis, sequence: soapbox, paste: {objects: [breakdance], coverage: 0.16365932679624373, drift: 0.2492268086462857, seed: 40}}
  paste_soapbox__car-shadow: {source: davis, sequence: soapbox, paste: {objects: [car-shadow], coverage: 0.12939682402951558, drift: 0.3357357102141423, seed: 41}}
