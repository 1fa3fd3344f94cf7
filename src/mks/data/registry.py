"""The registry of real data files that ``mks data fetch`` can get: relative path, sha256, size and pinned URL.

Each entry is ``path: (sha256, size in bytes, url)``. The URL is the file's raw copy in its public source
repository at a fixed commit; ``None`` means no single-file public URL is pinned (the file is only available from
a local mirror named by ``MKS_DATA_MIRROR``). The paths are the layout of the project's shared data folder, so a
mirror is simply a copy of that folder.
"""
from __future__ import annotations

REGISTRY: dict[str, tuple[str, int, str | None]] = {
    "bags/jackal/test_2026-02-19-11-53-31.bag": ("420c47d29ca7f3fd6564d183892fe961107457797c0d928710e17bbffc337717", 1699737, None),
    "bags/luminar/test.bag": ("b6635cf0b7fa6ea8662ac464038ddd860c7021703b2fd9e11fcb324fb5860fd5", 3835840, None),
    "bags/turtlebot4/macfirst_floor_take_2_0.db3": ("9cc922b4a9cf1f1760111269afad51759ea712b7f36e743a3566c6d42d8df2e9", 3317760, None),
    "bags/turtlebot4/metadata.yaml": ("23bc9ef662051624ef8a40f1abeee4bf51d7acdce4b41fbc93eadfd3971d0bde", 2891, None),
    "bunny/bun.conf": ("4e205d6675e6284e5b185ed87cb8390884e103fd1bb9f9b54e340be7708aebeb", 916, None),
    "bunny/bun000.ply": ("688d6b5ef4f8aebaeed9af9ed1605b6f4985a8e845ff5c015924f9b1d13f4b05", 2233239, None),
    "bunny/bun045.ply": ("ac61fef9a82c1a963fb33167209dbee5507cccddefed7b6c516c6c4cbd64eb2f", 2210720, None),
    "bunny/bun_zipper_res2.ply": ("8faa052bb08cf1625eec97b6508baceee11eec9cf28f83f6a9d4547ab15d7761", 658744, None),
    "bunny/bun_zipper_res3.ply": ("d628625d14fbe5deecb123536b515405c522984d43488cc24f91980eb75edadc", 148524, None),
    "classify/ism_train_cat.pcd": ("de46e5eb530dc4dc4e93937aedae140dce12d22a51426ee3ea5da81ee6662b8c", 126700, None),
    "classify/ism_train_horse.pcd": ("560beb5e3616512ad8f16dd54b8480ded4896404c914a1507c5c87e66953f425", 131382, None),
    "classify/ism_train_lioness.pcd": ("5d15fd95797f6401adb99b0140996ac8f2e8d6c07da13ea5a534eb0f1c4ba930", 128802, None),
    "classify/ism_train_michael.pcd": ("041382e6c92b2034ce17900d0f8dc5c502d6f91b54564f8c801921944c32de7a", 130170, None),
    "classify/ism_train_wolf.pcd": ("5eda3e88697be6347f20855245afaa5fe0275456e674fe5493224e95741a7884", 127135, None),
    "classify/mosd_learn_segments_box_vs_cylinder.npz": ("476a6c56fa94772af0b34414059dff72a7ace9707c4c429c86688a14572027c5", 3977909, None),
    "meshes/box.STL": ("196ea36c66e96d56997af8a9a9effac779aac95d43b0bce49cf5a2befdec6b80", 447784, 'https://raw.githubusercontent.com/mikedh/trimesh/7f64e45ef9a5e8e0b053fd740b7344b1e62419bb/models/box.STL'),
    "meshes/dragon_vrip_res4.obj": ("e523e47e846f3708533a606acef3bdaf033dfe5c1cfa1c2387099ffc4f69943c", 695508, None),
    "meshes/fandisk.obj": ("27e201141bf9c869b922ce4f03fdef7b5dfc62b7e721f77b44efae1e2aecdce9", 367112, None),
    "meshes/featuretype.ply": ("765b5771a7b13232ba3bea3bc89e0b8a477cb69ac4a9c1791bde0c700787ffc5", 342700, 'https://raw.githubusercontent.com/mikedh/trimesh/1c278d086608bf82339ad786483adacffc094531/models/featuretype.ply'),
    "meshes/fuze.ply": ("48331230eb7aa9b7871ea5845dce133f4ad7bf6d923382d1b2eef6110bbd686d", 50463, 'https://raw.githubusercontent.com/mikedh/trimesh/826eddff1ae51c44db446f92b6bf5ef5258dd2c7/models/fuze.ply'),
    "meshes/suzanne.ply": ("08ba5aad744d2963f1462d35861c3a4fb627e6780e63bbedc50faee5b79685a5", 155800, 'https://raw.githubusercontent.com/mikedh/trimesh/12128b5e5d1953661c84bdaefecc6978c7533c9a/models/suzanne.ply'),
    "meshes/teapot.stl": ("2c0c36eba0f33d0f10429e9f7e06bf34fa3df0bc9ee1082fd32eb89cd483e9b6", 44784, 'https://raw.githubusercontent.com/mikedh/trimesh/acc84fe802b74c1003a1c9bbdada9575a151580e/models/teapot.stl'),
    "meshes/torus.STL": ("91441a7f60479bda93c59dd88134da3b4f33d1df71729fe71e1b2ae989974da3", 435084, 'https://raw.githubusercontent.com/mikedh/trimesh/4624c3926f1fc527bae4e8d4bcdc72eab57319ac/models/torus.STL'),
    "mosd/learn0.pcd": ("e103378b01afaa96bc6f40760074e578f9f65da0c1f8db2b8e078cfa880e0f51", 1839104, 'https://raw.githubusercontent.com/PointCloudLibrary/data/7cf9b25482747e90aa76795308b0cc9f958ffbf5/segmentation/mOSD/learn/learn0.pcd'),
    "mosd/learn17.pcd": ("d5b28c139cb81b0a8d7b05c6519062a75f04f4d7adbab119f454f6134bfe705d", 2045592, 'https://raw.githubusercontent.com/PointCloudLibrary/data/f19bd9a2a1de55a26f70527606edb68e4088cc74/segmentation/mOSD/learn/learn17.pcd'),
    "mosd/learn25.pcd": ("34f2a141bbe2ddf423ebfdb989b8d06aa591039b3e3ebcb9bd5790427eb063c7", 1979831, 'https://raw.githubusercontent.com/PointCloudLibrary/data/7cf9b25482747e90aa76795308b0cc9f958ffbf5/segmentation/mOSD/learn/learn25.pcd'),
    "mosd/learn33.pcd": ("89b95c3bee2bb01244bf98e96bc7a396f80595f85909448ab107781dd36f6fdc", 2001627, 'https://raw.githubusercontent.com/PointCloudLibrary/data/7cf9b25482747e90aa76795308b0cc9f958ffbf5/segmentation/mOSD/learn/learn33.pcd'),
    "pcl/bun0.pcd": ("d714de14c068adad5577db8129dbfd9455b0bda78ad4c03d68d988e693a2c04d", 32101, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/7eb04c271cd326471722232aa643d8257b8d3540/test/bun0.pcd'),
    "pcl/bun4.pcd": ("11c29f96e049e88f650cf215eb38a84ef9f9478a8c470f2605c72dde751da81c", 9782, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/e48844675c42442f7de53051ab00abf68f8d6a2d/test/bun4.pcd'),
    "pcl/kdtree__kdtree_unit_test_results.xml": ("2ff5228fdb3fc4c07ff0b36b5eb6efbf5cef8e6e285578dd1de8b9f1f6ca6ab5", 502806, None),
    "pcl/milk.pcd": ("a9eb086e321f7dcf03c43da8148b3d25e09119d83aaaeafa9cb23d835e64b766", 92940, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/60f23794953e8eec5cff1761aac65c1856c9ce51/test/milk.pcd'),
    "pcl/milk_cartoon_all_small_clorox.pcd": ("16ad30dde1d667c55b091c7548f779bdadf02636285d36770d16e64e41639cf8", 2547006, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/6d74f93bea8e60da7c973a4738fc1e72f107af3a/test/milk_cartoon_all_small_clorox.pcd'),
    "pcl/milk_color.pcd": ("78023d6dd8d61265d66438d6324e697db41f19b5d3f5d20245e9ce4f4428e903", 146087, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/60f23794953e8eec5cff1761aac65c1856c9ce51/test/milk_color.pcd'),
    "pcl/milk_instance_indices_in_pcl_test_scene.txt": ("13087a9166189932a318e402f8d56a88c09b89aa0b3aee58026b3a94a814d8bc", 88230, None),
    "pcl/sac_plane_test.pcd": ("8595cd9086d16862300ed82ae1c7499a125943637ebca231e17844dab25c6e50", 250720, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/8e20325c1778a6839ee50905473541f9978918b5/test/sac_plane_test.pcd'),
    "pcl/table_scene_mug_stereo_textured.pcd": ("18bfaf82308e3c1a662486138d8309c957c2b73e61f58f71371e478eb8711464", 1726160, 'https://raw.githubusercontent.com/PointCloudLibrary/pcl/0ac4b321d76f4a849a1422d566cfe73ab6038e20/test/table_scene_mug_stereo_textured.pcd'),
    "terrain/samp11-utm-ground.pcd": ("8112c6ed6914d7434ee94ea97d692f07034323ef177e437af0737f197d0ecce6", 160348, 'https://raw.githubusercontent.com/PointCloudLibrary/data/4780e25361b1a7dd6cadc6dd3899e90ea58a2320/terrain/samp11-utm-ground.pcd'),
    "terrain/samp11-utm.pcd": ("0b2029dcd2c738e9c1631e553999f2c0995c59e2443c597b32cf928ebc1d1fb7", 285030, None),
    "terrain/samp12-utm-ground.pcd": ("51fce5a78172874d2cad7045e61b283acb22cc15d149d7799db9fb90c1727acd", 183780, 'https://raw.githubusercontent.com/PointCloudLibrary/data/4780e25361b1a7dd6cadc6dd3899e90ea58a2320/terrain/samp12-utm-ground.pcd'),
    "terrain/samp12-utm.pcd": ("6cf0e4a6ce8d4a1be35a79aad892e2a9552c9bbb333d47d630a213143a424d61", 374407, 'https://raw.githubusercontent.com/PointCloudLibrary/data/cca38a84a3a2c7c569812eac8a796e9278a8d8f5/terrain/samp12-utm.pcd'),
    "terrain/samp21-utm-ground.pcd": ("3529972af85fe5bd67bdd1886e28d321746a7f0dc7e7113157ee9123ad6e091a", 66259, 'https://raw.githubusercontent.com/PointCloudLibrary/data/4780e25361b1a7dd6cadc6dd3899e90ea58a2320/terrain/samp21-utm-ground.pcd'),
    "terrain/samp21-utm.pcd": ("9aebd0ed77388fa22835f07bde6bced1eb2bfc5a6260d18468b7e67993bed56f", 88760, 'https://raw.githubusercontent.com/PointCloudLibrary/data/4780e25361b1a7dd6cadc6dd3899e90ea58a2320/terrain/samp21-utm.pcd'),
    "terrain/samp22-utm-ground.pcd": ("d31b8a246d93b02fa748dbc2aaad56ea52d05ec6fcd6da109595794d88c74007", 141956, 'https://raw.githubusercontent.com/PointCloudLibrary/data/4780e25361b1a7dd6cadc6dd3899e90ea58a2320/terrain/samp22-utm-ground.pcd'),
    "terrain/samp22-utm.pcd": ("e436292b5950bee955b053d3990cc6b42e1d648f8923ad2b1ce62a79d336a5f5", 212615, 'https://raw.githubusercontent.com/PointCloudLibrary/data/cca38a84a3a2c7c569812eac8a796e9278a8d8f5/terrain/samp22-utm.pcd'),
    "terrain/samp23-utm-ground.pcd": ("9005cacb07b5b9aeb4a7890737aef83d8b6a1c601cac04d4abe5035a14980c69", 94502, 'https://raw.githubusercontent.com/PointCloudLibrary/data/cca38a84a3a2c7c569812eac8a796e9278a8d8f5/terrain/samp23-utm-ground.pcd'),
    "terrain/samp23-utm.pcd": ("35e872a6b4e36fa35f55d5f7bef2f159690c93e9aaa31bc24e4363d1e38dbd98", 177278, 'https://raw.githubusercontent.com/PointCloudLibrary/data/cca38a84a3a2c7c569812eac8a796e9278a8d8f5/terrain/samp23-utm.pcd'),
}
